"""Everything that touches files: loaders, writers, the session manifest, package data."""
