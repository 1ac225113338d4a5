"""vaedmp.dmp: the batched DMP core (``core``), the joint-space baseline (``joint``), config checks."""
