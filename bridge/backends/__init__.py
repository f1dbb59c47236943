"""The vehicles a mission flies on: the built-in simulator's launcher (the one module that
imports `sitl/`), real PX4 and real ArduCopter SITL instances, and what they share."""
