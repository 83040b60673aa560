"""The launcher and the command line: start a router, the robots and the dashboard, watch, stop cleanly."""
