"""`hil report`: the figures, step metrics and HTML page a controls engineer reads a run by."""
