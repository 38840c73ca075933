"""Peer methods built on outside libraries (OpenCV), kept out of the core like the other adapters."""
