"""Pipe inspection from perception: following, lost-pipe search, the section 16.1.1 mission."""
