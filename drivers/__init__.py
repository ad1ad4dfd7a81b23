"""The edges of auvbridge: configuration files, the command line, and (in later issues)
MAVLink and CAN links, log recording and replay."""
