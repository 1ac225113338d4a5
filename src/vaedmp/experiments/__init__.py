"""vaedmp.experiments"""
