"""lyapgrid: the command line, the in-process closed loop, studies, metrics, bag analysis and launcher."""
__version__ = "0.1.0"
