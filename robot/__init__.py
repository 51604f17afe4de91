"""intentbot.robot: the hardware abstraction layer, kinematics, configuration and the daemon.

Everything above the hardware (perception, inference, the daemon) talks to the protocols in
:mod:`robot.hal`; real drivers (:mod:`drivers`) and the PyBullet backend (:mod:`sim_backend`)
implement them. Arrows point downward: nothing here imports PyBullet or a CAN driver at module level.
"""
