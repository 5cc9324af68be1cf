"""The two-plane automatic ball balancer of Section 5.2: on a test carrier and on the machine."""
