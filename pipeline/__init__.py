"""devfab pipeline: engine, configuration, cache, CLI and the shared geometry core."""

__version__ = "0.1.0"
