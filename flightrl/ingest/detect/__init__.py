"""flightrl.ingest.detect"""
