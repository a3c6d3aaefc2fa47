"""exotraj.models"""
