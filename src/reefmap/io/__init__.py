"""Adapters to files: YAML configs, map archives (more formats in later issues)."""
