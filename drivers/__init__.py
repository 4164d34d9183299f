"""Bus access, the protocol codec (drivers/actuator.dbc) and the drive client."""
