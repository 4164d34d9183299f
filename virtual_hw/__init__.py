"""The virtual actuator: firmware model, dual-motor physics and its CAN node."""
