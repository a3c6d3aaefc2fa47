"""exotraj.control"""
