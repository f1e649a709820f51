"""Shared by the machine-layout tests: the lines every small test DBC starts with."""

DBC_HEAD = 'VERSION ""\nNS_ :\nBS_:\nBU_: ECU\n'
