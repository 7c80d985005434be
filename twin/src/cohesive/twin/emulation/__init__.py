"""The hardware emulator: rig physics, the robots' microcontroller firmware and the ptys they
talk on (``cohesive emulate``)."""
