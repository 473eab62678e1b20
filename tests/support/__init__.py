"""Helpers of the suite: free ports, scenario files, processes, an independent MAVLink client."""
