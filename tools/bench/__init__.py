"""``apfnav bench``: latency, throughput, APF cost and navigation quality."""
