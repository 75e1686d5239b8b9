"""hexfault.simulator service package."""
