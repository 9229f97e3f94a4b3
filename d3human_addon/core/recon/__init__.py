"""core.recon"""
