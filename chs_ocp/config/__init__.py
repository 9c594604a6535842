"""Configuration: parameter declarations, model files and their errors."""
