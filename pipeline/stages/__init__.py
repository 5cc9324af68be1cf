"""Stage functions: files in, files out, one module per stage."""
