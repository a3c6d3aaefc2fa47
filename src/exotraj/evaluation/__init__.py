"""exotraj.evaluation"""
