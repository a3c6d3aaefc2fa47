"""exotraj.data"""
