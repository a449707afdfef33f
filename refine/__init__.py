"""Refinement: neighbourhood sampling, GPLVM embedding, distance maps, bookmarks, the refinement service."""
