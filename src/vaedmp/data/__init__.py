"""vaedmp.data"""
