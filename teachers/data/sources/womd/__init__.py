"""Waymo Open Motion: TFRecord framing, the scenario protobuf and the windows."""
