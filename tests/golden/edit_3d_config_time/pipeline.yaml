stages: [align, laplace]
align: {scale: false}
laplace: {hard: false, omega: 50.0}
