"""intentbot.perception: colour detection and Kalman-filtered object tracks. Knows nothing of
PyBullet or CAN: it sees :class:`robot.hal.Frame` images and produces :mod:`robot.observation` records."""
