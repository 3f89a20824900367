"""Bundled scenario files (TOML), installed as ``flatctl.scenarios``."""
