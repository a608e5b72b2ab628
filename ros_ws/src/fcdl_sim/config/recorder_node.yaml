# Parameters of the MCAP recorder (fcdl_sim, node name "recorder").
recorder:
  ros__parameters:
    output: ""               # bag directory (metadata.yaml + <name>_0.mcap); empty: runs/record/<UTC time>
    layout: bag              # bag (rosbag2 directory) | file (one .mcap at output)
    topics: ["/env_spec", "/state", "/action", "/lcg", "/lcg/image", "/lcg/codes/image",
             "/scene/markers", "/scene/poses", "/diagnostics"]
    compression: zstd        # zstd | lz4 | none
    queue_depth: 1000        # subscription depth of the streamed topics
    flush_period: 1.0        # seconds between finished, flushed chunks (a SIGKILL loses at most this)
    diagnostics_period: 1.0  # seconds between /diagnostics arrays (0.0: off)
