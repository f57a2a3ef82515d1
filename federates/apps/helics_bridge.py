"""``kind: helics``: a cosim federate that is also a HELICS value federate (being written)."""
