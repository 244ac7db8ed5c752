"""Offline tools (the workstation side), one sub-package per stage of the method, in its order:

physics -> surrogates -> uncertainty -> calibration -> bundle

A later stage may import an earlier one, never the reverse (tests/test_layout.py checks);
``common`` holds the few helpers several stages share, and ``cli`` only assembles the stages'
``commands`` modules into ``offline-tools``.
"""
