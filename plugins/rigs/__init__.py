"""Built-in hand rigs."""
