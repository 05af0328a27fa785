"""Where the EKF kernel keeps what: indices of its parameter, output, counter, carry and
data-quality vectors (shared by :mod:`.kernel`, :mod:`.prediction`, :mod:`.plausibility`
and the estimator). Plain integers, so numba folds them as constants.
"""

from __future__ import annotations

# Motor parameters (see ``estimator.parameter_vector``).
RA0, LA, KE, KT, ALPHA, K0, KTF, KIR, HTH, JM, BF = range(11)
N_PARAMS = 11

#: Largest state vector: ``[ia, omega, theta, TL, lam]``.
N_MAX = 5

# Discretisations.
ZOH = 0
TRAPEZOID = 1
CRANK_NICOLSON = 2

# Columns of the output matrix, one row per recorded sample.
OUT_T = 0  # time of the recorded sample, s
OUT_IA = 1  # ia_hat, A
OUT_OMEGA = 2  # omega, rad/s
OUT_THETA = 3  # theta, K above ambient
OUT_TL = 4  # load torque, N*m (0 for 3 states)
OUT_VAR = 5  # 5..8: variances of ia (A^2), omega, theta, TL
OUT_INNOV = 9  # innovation of the recorded sample, A (NaN when it had no correction)
OUT_INNOV_RMS = 10  # RMS innovation over the samples since the previous record, A
OUT_IA_RMS = 11  # RMS of ia_hat over the interval, A (heating-equivalent current)
OUT_OMEGA_MEAN = 12  # mean omega over the interval, rad/s
OUT_OBSERVABLE = 13  # fraction of the interval's samples corrected with |ia_hat| >= obs_a
OUT_COUNT = 14  # samples in the interval
OUT_UNTRUSTED = 15  # samples in the interval without a correction (clipped / non-finite / held)
OUT_LAM = 16  # inductance ratio La_configured / La (1; 1 when not estimated)
OUT_VAR_LAM = 17  # its variance (1; 0 when not estimated)
OUT_FLAGGED = 18  # fraction of the interval's samples flagged implausible (held), 1
OUT_HELD = 19  # fraction held as a prediction for data quality, flagged or not yet, 1
OUT_NIS_MAX = 20  # largest window mean of the normalised innovation squared, 1
OUT_STUCK_MAX = 21  # largest window fraction of stuck current samples, 1
OUT_FROZEN_MAX = 22  # longest run of bit-identical currents while va moved, s
OUT_REASON = 23  # checks that fired in the flagged episode (REASON_* bits; 0: plausible)
OUT_NIS_MEAN = 24  # mean normalised innovation squared of the filter's corrections, 1
N_OUT = 25

# Counters returned by the kernel.
CNT_CLIPPED, CNT_NONFINITE, CNT_RESETS, CNT_GAPS, CNT_HELD, CNT_FLAGGED, CNT_EPISODES = range(7)
N_COUNTERS = 7

# Carried between batches: last time (s), last va (V), initialised flag, and the
# running sums of the interval statistics not yet written to a row.
CARRY_T, CARRY_VA, CARRY_INIT = range(3)
CARRY_SUM_I2, CARRY_SUM_W, CARRY_SUM_Y2, CARRY_N_Y, CARRY_N_OBS, CARRY_N, CARRY_N_UNTRUSTED = range(
    3, 10
)
# Running means over ~AVG_TAU_S of ia_hat^2 (A^2) and omega (rad/s): the operating
# point the thermal limits use.
CARRY_I2_AVG, CARRY_W_AVG = 10, 11
#: Carry of the versions before the data-quality checks (a snapshot this long is extended).
N_CARRY_V1 = 12
AVG_TAU_S = 1.0
# Interval statistics of the data-quality checks, for the next row: samples flagged and
# held, and the largest window statistics (see OUT_*).
CARRY_N_FLAGGED, CARRY_N_HELD, CARRY_NIS_MAX, CARRY_STUCK_MAX, CARRY_FROZEN_MAX = range(12, 17)
# The data-quality state (see plausibility.py):
(
    DQ_HOLD,  # 1 while the samples are held as implausible (the state is a prediction)
    DQ_FLAG,  # 1 once the hold has persisted: the data are flagged implausible
    DQ_HOLD_T,  # when the hold began, s
    DQ_GOOD_T,  # time of the state the hold carries (the last good one), s
    DQ_FLAG_T,  # when the flag was raised, s
    DQ_PASSING,  # 1 while every check passes during a hold
    DQ_PASS_T,  # since when they pass, s
    DQ_REASON,  # REASON_* bits of the checks that fired during this hold
    DQ_LAST,  # REASON_* bits of the checks that fired in the last window
    DQ_GRACE_T,  # until when the innovation check waits (start, gap, resume), s
    DQ_WIN_END,  # end of the present window, s
    DQ_WIN_N,  # samples in it
    DQ_NIS_SUM,  # sum of the normalised innovations squared in it
    DQ_NIS_N,  # and their number
    DQ_STUCK_N,  # samples in it repeating the previous current bit for bit, unexpectedly
    DQ_FROZEN,  # longest run of identical currents in it while va moved, s
    DQ_RUN_T,  # start of the present run of identical currents, s
    DQ_VMIN,  # va range over that run, V
    DQ_VMAX,
    DQ_IA_PREV,  # the last trusted current sample, A
    DQ_PREV_OK,  # 1 if the last sample was trusted
    DQ_SUM_U,  # during a hold: sum of the input voltage over the window, V
    DQ_SUM_I,  # and of the measured current, A
    DQ_CHK_IA,  # during a hold: the check filter's current, A
    DQ_CHK_P,  # and its variance, A^2
    DQ_I2_HOLD,  # the held mean square current (the last good ~1 s), A^2
    DQ_W_HOLD,  # the held mean speed, rad/s
    DQ_TH_COOL,  # the temperature had the motor carried no current since the hold began, K
    DQ_NSNAP,  # last good states kept (0, 1 or 2)
    DQ_END_T,  # when the last flagged episode ended, s (0: none yet)
    DQ_END_GOOD_T,  # its DQ_GOOD_T, s
    DQ_END_FLAG_T,  # its DQ_FLAG_T, s
    DQ_END_REASON,  # its DQ_REASON
) = range(17, 50)
#: Two last good states, the older first: ``[t, i2_avg, w_avg, x (N_MAX), P (N_MAX^2)]``.
SNAP_T, SNAP_I2, SNAP_W, SNAP_X = 0, 1, 2, 3
SNAP_P = SNAP_X + N_MAX
SNAP_SIZE = SNAP_P + N_MAX * N_MAX
CARRY_SNAP_A = 50
CARRY_SNAP_B = CARRY_SNAP_A + SNAP_SIZE
#: Carry of the versions before the range check (a snapshot this long is extended).
N_CARRY_V2 = CARRY_SNAP_B + SNAP_SIZE
# The range check (see plausibility.py):
(
    DQ_RANGE_N,  # steps in the present window whose temperature was projected onto its range
    DQ_RANGE_UNTIL,  # a hold begun for the range fails its checks until then, s
    ZC_RUN,  # how many of the last samples had no current (0, 1, 2: counted up to 2)
    DCR_T0,  # end of the blocked interval the open DC-resistance span began after, s (0: none)
    DCR_SV,  # sum of va over the span, V
    DCR_SI,  # sum of ia over the span, A
    DCR_N,  # samples in it
    DCR_SE,  # sum of the EMF readings in it, V
    DCR_SE2,  # and of their squares, V^2
    DCR_NE,  # EMF readings in it
    CARRY_SUM_NIS,  # sum of the filter's normalised innovations squared for the next row
    CARRY_N_NIS,  # and their number
    DCR_TL,  # end of the span's last blocked interval, s
    ZC_E1,  # the last EMF candidate (a blocked interval's voltage), V
    ZC_T1,  # its time, s
    ZC_E2,  # the one before, V
    ZC_T2,  # its time, s
    ZC_VMIN,  # the lowest EMF candidate of the present run without current, V
    ZC_VMAX,  # and the highest
    DCR_LAST_T,  # when the last DC-resistance reading corrected the temperature, s (0: never)
    ZC_I1,  # the current of the last sample, A
    ZC_I2,  # and of the one before, A
) = range(N_CARRY_V2, N_CARRY_V2 + 22)
N_CARRY = N_CARRY_V2 + 22

# Data-quality settings vector (``estimator.plausibility_vector``).
(
    PL_ENABLED,  # 1: check and hold; 0: statistics only
    PL_WINDOW_S,  # window of the statistics, s
    PL_NIS_ON,  # window mean NIS that starts a hold, 1
    PL_NIS_OFF,  # check filter's window mean NIS below which a held sample passes, 1
    PL_STUCK_STEP_A,  # |innovation| of a repeated sample that makes it stuck, A
    PL_STUCK_ON,  # window fraction of stuck samples that starts a hold, 1 (passes below half)
    PL_FROZEN_S,  # run of identical currents while va moves that is frozen, s
    PL_FROZEN_V,  # va span over the run that counts as moving, V
    PL_DC_A,  # DC current the held state predicts above which none or the reverse fails, A
    PL_PERSIST_S,  # a hold lasting this long with a check failing is flagged, s
    PL_CLEAR_S,  # every check passing this long ends a hold, s
    PL_GRACE_S,  # the innovation check waits this long after a start, gap or resume, s
    PL_RISE_MIN,  # lowest temperature rise the winding can have, K (the filter's lower bound)
    PL_RISE_MAX,  # highest, K
    PL_RANGE_HOLD_S,  # a hold begun because the samples asked for a rise beyond them lasts, s
    PL_ZERO_A,  # |ia| below which a sample carries no current, A (0: EMF readings off)
    PL_EMF_VAR,  # variance of an EMF reading, V^2
    PL_DC_WINDOW_S,  # shortest span a DC resistance is read over, s
    PL_RISE_MIN_STRICT,  # the range before the Ra0 uncertainty widens it, K: what the
    PL_RISE_MAX_STRICT,  # range check holds the samples to for RANGE_RECALL_S after one
) = range(20)
N_PL = 20
#: After samples have once asked for a rise beyond the range, s: the Ra0 uncertainty no
#: longer widens the range the check holds them to (the filter's projection still does).
RANGE_RECALL_S = 3600.0

# Which check fired (bits of OUT_REASON / DQ_REASON), most specific first.
REASON_FROZEN = 1  # bit-identical current samples while the voltage moves
REASON_FLAT = 2  # the current stops where the model says it moves on (flat tops)
REASON_SIGN = 4  # the measured mean current opposes the one the voltage drives
REASON_ZERO = 8  # no current where the voltage drives one
REASON_NIS = 16  # innovations far beyond the filter's own variance
REASON_RANGE = 32  # the samples ask for a winding temperature the motor cannot have
