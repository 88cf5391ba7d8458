"""The board link: the board protocol and the companion's end of it."""
