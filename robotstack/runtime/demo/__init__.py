"""``robotstack demo``: maps 1-4 under conditions 1-4, then closed-loop drives with the map
selector in the simulator (paper 000, Section III). See docs/demo.md."""
