"""The Table 4 procedures, the spec, signal analysis and scoring of recordings."""
