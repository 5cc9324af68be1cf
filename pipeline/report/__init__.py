"""The report stage: one self-contained HTML file from a build folder."""
