"""flightrl.env"""
