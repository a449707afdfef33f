"""The manifold of natural faces: corpus, balancing, DAE training (torch), the run-time projection (numpy), eval."""
