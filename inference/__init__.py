"""intentbot.inference: behaviour modules (state variables, learned value functions, policies) and
intention inference from the rise and fall of their state values. Knows nothing of PyBullet or CAN."""
