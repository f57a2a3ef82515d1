"""cosim federate framework: HELICS-style federates over eclipse-zenoh with a lockstep time coordinator."""
