"""vaedmp.viz"""
