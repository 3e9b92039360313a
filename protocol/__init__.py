"""The wire protocol every drone and tool speaks: models, codec, keys, authentication.

Pure code: no Zenoh, no asyncio, no sockets and nothing from drone_agent.
"""
