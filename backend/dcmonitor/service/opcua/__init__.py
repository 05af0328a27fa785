"""The OPC UA server for PLCs and SCADA (``DCMONITOR_OPCUA_URL``): every drive's estimate,
thermal limits and alarm level as variables with engineering units, updated as batches
are applied. ``variables`` says what each drive exposes (pure); ``server`` runs it."""
