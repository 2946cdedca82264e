"""The Falcon vehicle simulator: true physics, thruster saturation and noisy
underwater sensors.  It knows nothing of control (DESIGN.md section 1)."""
