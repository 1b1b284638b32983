"""MCAP logging internals: schemas, the file core, the shared-memory ring, the writer
process, the sinks, and the reader with recovery. The public face is :mod:`hil.mcaplog`."""
