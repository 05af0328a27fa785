"""dcmonitor: sensorless speed and armature-temperature monitoring for brushed DC drives."""

__version__ = "0.1.0"
