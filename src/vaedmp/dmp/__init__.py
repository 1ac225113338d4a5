"""vaedmp.dmp"""
