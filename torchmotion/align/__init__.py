"""torchmotion.align (see DESIGN.md section 2)."""
