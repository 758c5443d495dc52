"""flightrl.ingest"""
