"""Three-phase phasor grid solver (pure numpy/scipy); no bus imports."""
