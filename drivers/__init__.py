"""intentbot.drivers: real hardware behind the :mod:`robot.hal` protocols (ODrive CAN, OpenCV camera)."""
