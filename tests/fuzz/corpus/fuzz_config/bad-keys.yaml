sfm: {knn: [1, 2]}
unknown_key: 1
