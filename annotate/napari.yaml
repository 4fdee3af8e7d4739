name: facedisk
display_name: facedisk
contributions:
  commands:
    - id: facedisk.read_session
      title: Open a facedisk session
      python_name: facedisk.annotate._reader:get_reader
    - id: facedisk.annotate_widget
      title: facedisk annotation
      python_name: facedisk.annotate._widget:AnnotateWidget
  readers:
    - command: facedisk.read_session
      filename_patterns: ["*.h5", "*.hdf5"]
      accepts_directories: false
  widgets:
    - command: facedisk.annotate_widget
      display_name: facedisk annotation
