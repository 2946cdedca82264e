"""The Falcon vehicle simulator: true physics, thruster saturation and noisy
underwater sensors.  It knows nothing of control (docs/architecture.md)."""
