"""Perception of garments: the methods of Stria's thesis (ch. 3, 5 and 6), on numpy and OpenCV."""
