"""hexfault.stage2 service package."""
