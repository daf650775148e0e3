"""C templates of the native FMUs (package data: fragments concatenated into one source file)."""
