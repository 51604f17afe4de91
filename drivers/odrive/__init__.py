"""ODrive CANSimple (firmware 0.6.x: ODrive S1, Pro, Micro): pure protocol and the wheel driver."""
