"""The MCAP archive of one recording: its schema, writer, reader and previews."""
