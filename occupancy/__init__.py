"""occupancy — see DESIGN.md."""
