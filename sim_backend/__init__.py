"""intentbot.sim_backend: PyBullet in place of the hardware, below the same :mod:`robot.hal`
protocols: simulated ODrive nodes on a python-can bus, a rendered camera and a fast geometric one."""
