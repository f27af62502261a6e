"""ehas.design."""
