"""sim2d — see DESIGN.md."""
