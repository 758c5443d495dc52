"""flightrl.train"""
