"""vaedmp.sweep"""
