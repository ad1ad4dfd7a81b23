"""Physical constants used across the model."""

#: Standard gravity (m/s²), used to turn masses, kgf and displaced volumes into forces.
GRAVITY = 9.80665
