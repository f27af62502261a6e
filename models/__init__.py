"""ehas.models."""
