"""Contact-sheet preview renderer."""
