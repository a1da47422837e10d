"""perception — see DESIGN.md."""
