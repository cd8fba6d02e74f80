"""Skills: behaviours that set task references each cycle."""
