"""ehas.solvers."""
