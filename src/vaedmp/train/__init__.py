"""vaedmp.train"""
