"""Reports: tables, figures and crash-safe result files."""
