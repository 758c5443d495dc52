"""flightrl.viz"""
