"""hexfault.recorder service package."""
