"""The first demo's scripted feed (replaced by the twin's cameras through perception later)."""
