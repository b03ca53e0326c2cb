"""Training, data generation and export for handmocap's models (imports the add-on's core)."""
