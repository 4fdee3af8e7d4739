name: facedisk
display_name: facedisk
contributions:
  commands: []
