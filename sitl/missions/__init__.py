"""Scripted flights over MAVLink, the same for every autopilot: QGroundControl plans
(:mod:`.plan`: read, check, write), the helpers the MAVSDK flight scripts share (:mod:`.kit`:
connection, autopilot clock, telemetry monitor, verdict) and the ``.plan`` flight itself
(:mod:`.fly_plan`). The scripts and plans are in the project's ``missions/``.
"""
