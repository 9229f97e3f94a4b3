"""core.body"""
