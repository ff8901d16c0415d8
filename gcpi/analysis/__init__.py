"""Analysis: distance heatmaps, visitation maps, learning curves with seed bands, geodesic distances."""
