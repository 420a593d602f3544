"""Adapters to other libraries' interfaces (imported only when asked for)."""
