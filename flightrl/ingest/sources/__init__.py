"""flightrl.ingest.sources"""
