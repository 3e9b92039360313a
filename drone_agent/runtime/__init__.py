"""The asyncio agent: adapters that own one resource each (camera, MAVLink, Zenoh, SQLite)."""
