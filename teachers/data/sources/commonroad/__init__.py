"""CommonRoad XML recordings (NGSIM among them): the file reader and its windows."""
