"""The look map's vocabulary, shared by the simulator that draws it and the file format that stores it.

A look map (`jaxdrive.sim.look.look_map`) gives each cell of a SHAPE grid over
the 88 x 200 frame (4 x 4 pixels a cell) one of CODES: nothing, the route the
car is about to drive over (under 8 m ahead), the route further ahead (8-30 m),
another road user, or the road user on the route ahead; and, in maps drawn with
the ground (`look_map(state, ground=True)`), the sidewalk and the lane markings
ahead where none of those lies.
"""

SHAPE = (22, 50)  # cells over the 88 x 200 frame
CODES = ("none", "route_near", "route_far", "road_user", "route_agent", "sidewalk", "marking")
NONE, ROUTE_NEAR, ROUTE_FAR, ROAD_USER, ROUTE_AGENT, SIDEWALK, MARKING = range(len(CODES))
