"""Worst-case analysis (section 4): the complementer plane algorithm in 2D flatland and its 3D
counting, the lower bound of section 4.1 made measurable, and 2D heuristics to compare against.

Modules: ``flatscene`` (discs and segments, 2D rays, kernel, brute force), ``flatland`` (the 2D
complementer plane structure), ``heuristics2d`` (2D provocative and uniform grid), ``complementer3d``
(projection diagrams of spheres on the direction sphere), ``lower_bound`` (outcomes and decision
depth), ``scenes2d`` (random and adversarial flatland scenes).
"""
