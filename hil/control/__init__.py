"""Pure control maths: no I/O, no clocks. numpy and scipy only."""
