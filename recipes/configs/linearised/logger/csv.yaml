backends: [csv]
project: trl_staterep
mode: null
group: null
