from dm1.toy.demo import main

main()
