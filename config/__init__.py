"""The robot configuration (``robot.toml``): its models, the simulator's defaults
(``config/sim.toml``, ``config/sim_arm6.toml``) and the kinematics each configuration names.

Every layer above the drivers reads the configuration (the services, the simulators, the
workstation, the command line), so it lives below them all: it imports only ``protocol``,
``calib`` and ``drivers``.
"""
