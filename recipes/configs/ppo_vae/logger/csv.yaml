backends: [csv]
