"""avatarbake's DAG engine, configuration, executors and command line."""

__version__ = "0.1.0"
