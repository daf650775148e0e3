"""C templates of the native signal sources (package data)."""
