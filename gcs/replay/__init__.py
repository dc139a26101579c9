"""Flight logs (tlog, ULog) turned into the live run's Rerun view: ``plumefleet replay``."""
