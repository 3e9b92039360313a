"""swarm-map: inspect a live swarm (status table, map picture, exports) and the zenoh-cli decoder."""
