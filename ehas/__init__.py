"""ehas: a workbench for electro-hydraulic active suspension control."""
__version__ = "0.1.0"
