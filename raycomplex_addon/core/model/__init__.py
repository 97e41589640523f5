"""The input configuration model (paper section 3): sphere scenes, rays, and the worst-case scenes."""
