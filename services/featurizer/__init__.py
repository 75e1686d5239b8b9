"""hexfault.featurizer service package."""
