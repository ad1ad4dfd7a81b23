"""The software-in-the-loop plant: the shared vehicle model integrated in time, its
environment (currents), the closed-loop runner behind ``auvbridge compare``, metrics and
reports. Imports :mod:`autopilot`'s model; the autopilot never imports this package.
"""
