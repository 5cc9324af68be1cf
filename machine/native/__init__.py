"""The force laws and spin loads as native Exudyn items, compiled from the component laws."""
