"""The RK-4 rig: its measurements, the influence-coefficient comparator, scoring and calibration."""
