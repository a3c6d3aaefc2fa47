"""exotraj.runtime"""
