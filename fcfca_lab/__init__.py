"""The experiment layer of fcfca-uav: scenario files, the in-process runner, sweeps, the
fault matrix, the full stack and the ``fcfca`` command.

It sits on top of everything else and nothing imports it: it uses the core
(:mod:`fcfca_uav.core`), the companion core (:mod:`fcfca_uav.companion`), the simulated
autopilot (:mod:`sitl_harness`) and the ground station (:mod:`ground_station`), while
``fcfca_uav``, ``sitl_harness`` and ``ground_station`` never import ``fcfca_lab``
(tests/test_layers.py enforces it).
"""
