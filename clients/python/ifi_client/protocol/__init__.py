"""The wire contract, pure: packet layouts, message types and their codecs, the packet and
stream decoders, the recording format and the simulator. No Zenoh, no serial port, no clock."""
