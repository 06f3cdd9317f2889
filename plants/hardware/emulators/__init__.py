"""Device emulators on pseudo-terminals: what CI plugs in where the robot's serial ports would be."""
