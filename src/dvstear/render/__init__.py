"""Rendering with ModernGL on headless EGL: meshes, GL context, projection, lit scene renderer.

ModernGL is imported lazily (in :mod:`dvstear.render.gl` and the renderers), so the math parts
(:mod:`~dvstear.render.meshes`, :mod:`~dvstear.render.projection`) work without a GL driver.
"""
