"""The SQLite parameter database: records with provenance, machine variants, import and export."""
