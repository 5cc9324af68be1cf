"""Validation against a machine-rig recording: contours, envelope errors, identification of xi."""
