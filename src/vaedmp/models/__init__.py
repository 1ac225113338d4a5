"""vaedmp.models"""
