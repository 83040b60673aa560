"""One robot as one OS process: its body, its control loop, and its Zenoh link to its parent."""
