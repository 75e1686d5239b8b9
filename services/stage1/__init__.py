"""hexfault.stage1 service package."""
