"""gym-electric-motor's drive for the accuracy study: the paper's motor, GEM's converters,
its static load with stepped Coulomb torque, and the schedule (see :mod:`.gem_plant`).

Assembled from GEM 3.0.3's own components (``gem.make`` with the motor, converter, load,
supply and solver given as instances); GEM's states are normalised by the limits set here.
Units: s, rad/s, A, V, N*m, ohm, H, kg*m^2.
"""

from __future__ import annotations

from bisect import bisect_right
from typing import Any, Literal

import gym_electric_motor as gem
from gym_electric_motor import physical_systems as ps

# ---------------------------------------------------------------------------------------
# The schedule. A shorter run truncates it.
#
#   time (s)   speed reference (rad/s)   Coulomb load (N*m, with load_steps)
#      0              86                        0
#     20               .                        1
#     40              50                        .
#     60               .                        4
#     70             100                        .
#    100              30                        .
#    110               .                        2
#    130              70                        .
#    170               0  (stop)                .
#    190              86  (restart)             .
#    200               .                        3
#
# The reference moves to each value at 20 rad/s^2 (REFERENCE_SLEW_RAD_S2).
# ---------------------------------------------------------------------------------------
#: (time s, speed reference rad/s) from that time on.
SPEED_REFERENCE_RAD_S: tuple[tuple[float, float], ...] = (
    (0.0, 86.0),
    (40.0, 50.0),
    (70.0, 100.0),
    (100.0, 30.0),
    (130.0, 70.0),
    (170.0, 0.0),
    (190.0, 86.0),
)
#: (time s, Coulomb load torque N*m) from that time on, with ``load_steps``.
COULOMB_LOAD_NM: tuple[tuple[float, float], ...] = (
    (0.0, 0.0),
    (20.0, 1.0),
    (60.0, 4.0),
    (110.0, 2.0),
    (200.0, 3.0),
)
DEFAULT_DURATION_S = 250.0

# The paper's motor (GEM's parameter names in the comments).
RA_OHM = 3.43  # r_a
LA_H = 0.034  # l_a
PSI_E_VS_PER_RAD = 0.9348  # psi_e: EMF constant V*s/rad = torque constant N*m/A
J_TOTAL_KG_M2 = 0.387  # j_rotor + j_load
J_LOAD_KG_M2 = 1e-3  # j_load (GEM divides by the load's own inertia: it must not be 0)
B_VISCOUS_NMS_PER_RAD = 0.0842  # b

# GEM's limits (states are normalised by them; beyond 1 GEM ends the episode).
SUPPLY_V = 240.0
OMEGA_LIMIT_RAD_S = 200.0
CURRENT_LIMIT_A = 25.0
VOLTAGE_LIMIT_V = 240.0

# Timing.
TAU_S = 1e-4  # GEM's step, s (10 kHz)
STEPS_PER_SAMPLE = 10
SAMPLE_PERIOD_S = TAU_S * STEPS_PER_SAMPLE  # 1 ms

Converter = Literal["switching", "averaged"]
_ENV_IDS: dict[str, str] = {
    "switching": "Finite-SC-PermExDc-v0",
    "averaged": "Cont-SC-PermExDc-v0",
}


class _SteppedCoulombLoad(ps.PolynomialStaticLoad):  # type: ignore[misc]
    """GEM's PolynomialStaticLoad whose constant term ``a`` (N*m) follows a step schedule in
    GEM's time (the ``t`` GEM passes to the load's ODE)."""

    _a: float  # GEM's constant term, N*m

    def __init__(self, steps: tuple[tuple[float, float], ...], b: float, j_load: float) -> None:
        super().__init__(load_parameter=dict(a=steps[0][1], b=b, c=0.0, j_load=j_load))
        self._step_t = [t for t, _ in steps]
        self._step_a = [a for _, a in steps]

    def _a_at(self, t: float) -> None:
        a = self._step_a[max(bisect_right(self._step_t, t) - 1, 0)]
        if a != self._a:
            # What GEM's constructor and set_j_rotor derive from a.
            self._a = a
            self._load_parameter["a"] = a
            self._omega_lim = a / self._j_total * self.tau_decay

    def mechanical_ode(self, t: float, mechanical_state: Any, torque: float) -> Any:
        self._a_at(t)
        return super().mechanical_ode(t, mechanical_state, torque)

    def mechanical_jacobian(self, t: float, mechanical_state: Any, torque: float) -> Any:
        self._a_at(t)
        return super().mechanical_jacobian(t, mechanical_state, torque)


def make_env(converter: Converter, load_steps: bool) -> Any:
    """GEM's speed-control environment for ``converter`` with the paper's motor."""
    torque_limit_nm = PSI_E_VS_PER_RAD * CURRENT_LIMIT_A
    motor = ps.DcPermanentlyExcitedMotor(
        motor_parameter=dict(
            r_a=RA_OHM, l_a=LA_H, psi_e=PSI_E_VS_PER_RAD, j_rotor=J_TOTAL_KG_M2 - J_LOAD_KG_M2
        ),
        # GEM fills only limits left at 0 itself; its defaults (400 rad/s, 210 A, 38 N*m,
        # 60 V) are for another motor, so all four are set.
        limit_values=dict(
            omega=OMEGA_LIMIT_RAD_S, i=CURRENT_LIMIT_A, torque=torque_limit_nm, u=VOLTAGE_LIMIT_V
        ),
        # Only GEM's initialiser uses these (as bounds of the initial state, here 0).
        nominal_values=dict(omega=86.0, i=7.75, torque=PSI_E_VS_PER_RAD * 7.75, u=VOLTAGE_LIMIT_V),
    )
    load = _SteppedCoulombLoad(
        COULOMB_LOAD_NM if load_steps else ((0.0, 0.0),), B_VISCOUS_NMS_PER_RAD, J_LOAD_KG_M2
    )
    conv = (
        ps.FiniteFourQuadrantConverter(tau=TAU_S)
        if converter == "switching"
        else ps.ContFourQuadrantConverter(tau=TAU_S)
    )
    env = gem.make(
        _ENV_IDS[converter],
        supply=ps.IdealVoltageSupply(u_nominal=SUPPLY_V),
        converter=conv,
        motor=motor,
        load=load,
        ode_solver=ps.EulerSolver(),
        tau=TAU_S,
        # Every state's limit is checked (GEM's default checks the current only).
        constraints=("all_states",),
        # GEM's initialize() turns an empty tuple into "no visualisation" (its default, a
        # MotorDashboard, keeps every step's data in memory).
        visualization=(),
    )
    uenv = env.unwrapped
    if uenv.visualizations:
        raise RuntimeError("GEM kept a visualisation")
    psys = uenv.physical_system
    expected = dict(omega=OMEGA_LIMIT_RAD_S, i=CURRENT_LIMIT_A, u=VOLTAGE_LIMIT_V, u_sup=SUPPLY_V)
    for name, value in expected.items():
        if psys.limits[psys.state_positions[name]] != value:
            raise RuntimeError(f"GEM's limit on {name} is {psys.limits}, not {value}")
    return env
