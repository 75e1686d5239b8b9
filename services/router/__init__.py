"""hexfault.router service package."""
