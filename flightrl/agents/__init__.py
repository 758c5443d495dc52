"""flightrl.agents"""
