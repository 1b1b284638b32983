"""Back from the log: re-run a logged experiment offline (`hil replay --check`), against
another controller (`--controller`), or put its frames back on a bus (`--bus`)."""
