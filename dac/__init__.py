"""Pure DAC controller (paper eqs. 9-13) and pure control-side logic; no bus imports."""
