"""ambujax: differentiable design of active vibration isolation for ambulance compartments."""
